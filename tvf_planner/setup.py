from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'tvf_planner'


def shipped_models():
    """The trained checkpoints at the repository root (models/*.pt), installed into
    share/tvf_planner/models, where tvf_planner.models.shipped finds them in an install that
    is not the source tree (colcon build without --symlink-install, pip install)."""
    here = os.path.dirname(os.path.realpath(__file__))
    folder = os.path.relpath(os.path.join(here, '..', 'models'))
    return sorted(glob(os.path.join(folder, '*.pt')))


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
        ('share/' + package_name + '/models', shipped_models()),
    ],
    install_requires=['numpy', 'pyyaml', 'scipy', 'torch', 'tqdm',
                      'tvf_perception', 'tvf_executor'],
    zip_safe=True,
    maintainer='TVF-ROS developers',
    maintainer_email='tvf-ros@example.com',
    description=open('package.xml').read().split('<description>')[1].split('</description>')[0],
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'planner_node = tvf_planner.nodes.planner_node:main',
            'teleop_node = tvf_planner.nodes.teleop_node:main',
        ],
    },
)
