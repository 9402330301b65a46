from setuptools import find_packages, setup

package_name = "inverter_plant"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="maintainers",
    maintainer_email="maintainers@users.noreply.hinfinitycontrol.example",
    description="Simulated single-phase inverter plants and their ROS 2 node.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "plant_node = inverter_plant.plant_node:main",
        ],
    },
)
