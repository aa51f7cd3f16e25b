from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'tvf_sim_bridge'


def share_tree(folder):
    """Install every file below `folder` into share/<package>/<folder>, keeping sub-folders."""
    entries = []
    for directory, _, files in os.walk(folder):
        if files:
            entries.append((os.path.join('share', package_name, directory),
                            [os.path.join(directory, f) for f in files]))
    return entries


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        *share_tree('config'),
        ('share/' + package_name + '/launch', glob('launch/*.py')),
    ],
    install_requires=['numpy', 'pyyaml', 'pybullet', 'opencv-python-headless', 'tqdm',
                      'tvf_perception', 'tvf_executor', 'tvf_planner'],
    zip_safe=True,
    maintainer='TVF-ROS developers',
    maintainer_email='tvf-ros@example.com',
    description=open('package.xml').read().split('<description>')[1].split('</description>')[0],
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'sim_bridge_node = tvf_sim_bridge.sim_bridge_node:main',
            'tvf-generate-demos = tvf_sim_bridge.tools.generate_demos:main',
            'tvf-train = tvf_sim_bridge.tools.train:main',
            'tvf-evaluate = tvf_sim_bridge.tools.evaluate:main',
            'tvf-demo = tvf_sim_bridge.tools.demo:main',
        ],
    },
)
