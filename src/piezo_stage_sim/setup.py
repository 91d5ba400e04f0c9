"""ament_python package piezo_stage_sim; also installable with pip."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'piezo_stage_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/piezo_stage_sim']),
        ('share/piezo_stage_sim', ['package.xml']),
        ('share/piezo_stage_sim/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Piezo stage suite maintainers',
    maintainer_email='lab@example.org',
    description='Two-axis Dahl-hysteresis piezo stage model and simulator node',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'dahl_plant = piezo_stage_sim.plant_node:main',
        ],
    },
)
