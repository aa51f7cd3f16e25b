"""pybullet stand-in for the Panda, the suction cup and the cameras; TVF tasks, oracle and metrics."""
