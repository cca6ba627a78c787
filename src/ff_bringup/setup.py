from glob import glob

from setuptools import find_packages, setup

package_name = 'ff_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('share/' + package_name + '/dds', glob('dds/*.xml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ff_compensator maintainers',
    maintainer_email='maintainers@users.noreply.github.com',
    description='Pipeline runner, MCAP recorder, replay and report.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'record = ff_bringup.record:main',
            'demo = ff_bringup.demo:main',
            'replay = ff_bringup.replay:main',
            'report = ff_bringup.report:main',
            'table1 = ff_bringup.table1:main',
            'recover = ff_bringup.recover:main',
            'identify = ff_bringup.identify:main',
            'send_goal = ff_bringup.send_goal:main',
        ],
    },
)
