from glob import glob

from setuptools import find_packages, setup

package_name = 'natosc_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.urdf')),
        # ros2 run looks only in lib/<package>/: a colcon build puts the console scripts
        # there through setup.cfg, a plain pip install only these wrappers.
        ('lib/' + package_name, glob('scripts/lib/*')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='natosc_ros developers',
    maintainer_email='natosc@example.com',
    description='Identify mass, centre of mass and inertia of a torque-controlled arm from '
                'its natural oscillations; with a simulated arm (pybullet or MuJoCo).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'sim_node = sim_node.node:main',
            'sim_with_controller = sim_node.with_controller:main',
            'controller = natosc_ros.controller:main',
            'identifier = natosc_ros.identifier:main',
            'identify_offline = natosc_ros.identify_offline:main',
        ],
    },
)
