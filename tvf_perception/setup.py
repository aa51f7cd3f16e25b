from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'tvf_perception'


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
    install_requires=['numpy', 'pyyaml'],
    zip_safe=True,
    maintainer='TVF-ROS developers',
    maintainer_email='tvf-ros@example.com',
    description=open('package.xml').read().split('<description>')[1].split('</description>')[0],
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'perception_node = tvf_perception.perception_node:main',
            'tvf-import-calibration = tvf_perception.import_calibration:main',
        ],
    },
)
