from setuptools import find_packages, setup

package_name = 'ff_common'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ff_compensator maintainers',
    maintainer_email='maintainers@users.noreply.github.com',
    description='Shared core of the feedforward servo pipeline: validation, deadline loop, '
                'servo model, taught data and the ROS helpers.',
    license='Apache-2.0',
    entry_points={'console_scripts': []},
)
