"""ament_python package piezo_msgs_py; also installable with pip."""
from setuptools import find_packages, setup

package_name = 'piezo_msgs_py'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['fastdds_graph.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/piezo_msgs_py']),
        ('share/piezo_msgs_py', ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Piezo stage suite maintainers',
    maintainer_email='lab@example.org',
    description=('Topic contract, parameter helpers and MCAP bag recorder for the piezo stage '
                 'suite'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'bag_recorder = piezo_msgs_py.recorder_node:main',
        ],
    },
)
