"""ament_python package piezo_gcs; also installable with pip."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'piezo_gcs'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/piezo_gcs']),
        ('share/piezo_gcs', ['package.xml']),
        ('share/piezo_gcs/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Piezo stage suite maintainers',
    maintainer_email='lab@example.org',
    description='GCS 2.0 piezo controller: TCP client, emulator and the gcs_bridge node',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'gcs_emulator = piezo_gcs.emulator:main',
            'gcs_bridge = piezo_gcs.bridge_node:main',
        ],
    },
)
