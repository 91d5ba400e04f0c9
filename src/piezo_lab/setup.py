"""ament_python package piezo_lab; also installable with pip."""
from setuptools import find_packages, setup

package_name = 'piezo_lab'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/piezo_lab']),
        ('share/piezo_lab', ['package.xml']),
        ('share/piezo_lab/layouts', ['layouts/piezo_stage.json']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Piezo stage suite maintainers',
    maintainer_email='lab@example.org',
    description=('The piezo-lab tooling: experiments, ros engine, report, analysis, bench, '
                 'faults, up, the Foxglove live view'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'piezo-lab = piezo_lab.cli:main',
            'live_view = piezo_lab.live_view:main',
        ],
    },
)
