"""Install the serialdyn_ros ament_python package."""

from glob import glob
import os

from setuptools import find_packages
from setuptools import setup

package_name = 'serialdyn_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench', 'bench.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'), sorted(glob('config/*.yaml'))),
        (os.path.join('share', package_name, 'config', 'urdf'), sorted(glob('config/urdf/*'))),
        (os.path.join('share', package_name, 'config', 'ros2_control'),
         sorted(glob('config/ros2_control/*.yaml'))),
        (os.path.join('share', package_name, 'launch'), sorted(glob('launch/*.launch.py'))),
    ],
    install_requires=['setuptools'],
    extras_require={
        'test': ['pytest', 'hypothesis', 'pin', 'example-robot-data'],
        'plot': ['matplotlib'],
        'record': ['mcap-ros2-support'],
    },
    zip_safe=True,
    maintainer='serialdyn developers',
    maintainer_email='dev@serialdyn.invalid',
    description=(
        'Coupled dynamics of two serially connected arms, built by composition '
        'and checked against a direct derivation.'
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'serialdyn = serialdyn_ros.cli:main',
            'dynamics_node = serialdyn_ros.ros.dynamics_node:main',
            'sim_node = serialdyn_ros.ros.sim_node:main',
            'reference_node = serialdyn_ros.ros.reference_node:main',
            'demo = serialdyn_ros.ros.demo:main',
            'payload_estimator = serialdyn_ros.ros.payload_estimator:main',
        ],
    },
)
