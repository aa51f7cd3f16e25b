"""pybullet stand-in for the Panda, suction cup and cameras; TVF tasks, oracle, metrics."""
