"""ament_python package piezo_controllers; also installable with pip."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'piezo_controllers'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/piezo_controllers']),
        ('share/piezo_controllers', ['package.xml']),
        ('share/piezo_controllers/launch', glob('launch/*.launch.py')),
        ('share/piezo_controllers/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Piezo stage suite maintainers',
    maintainer_email='lab@example.org',
    description=('Trajectory, inverse-Dahl feedforward, adaptive dither and position PID for a '
                 'piezo stage'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'trajectory_generator = piezo_controllers.nodes.trajectory_node:main',
            'inverse_dahl_feedforward = piezo_controllers.nodes.feedforward_node:main',
            'adaptive_dither_pid = piezo_controllers.nodes.adaptive_dither_node:main',
            'composed_graph = piezo_controllers.nodes.composed_graph:main',
        ],
    },
)
