from glob import glob

from setuptools import find_packages, setup

package_name = "scenario_runner"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    # The paper's experiment files travel with the module that loads them.
    package_data={package_name: ["experiments/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/experiments", glob("scenario_runner/experiments/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="maintainers",
    maintainer_email="maintainers@users.noreply.hinfinitycontrol.example",
    description="The paper experiments: timelines, recording, reports and the run command.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "scenario_node = scenario_runner.scenario_node:main",
            "run_experiment = scenario_runner.run_experiment:main",
            "table2 = scenario_runner.table2:main",
            "bandwidth_study = scenario_runner.study:main",
            "thd_study = scenario_runner.power_quality:main",
            "compare_dc = scenario_runner.comparison:main",
            "structured_icov = scenario_runner.structured_icov:main",
            "paper_plant = scenario_runner.paper_plant:main",
            "robust_analysis = scenario_runner.robust_analysis:main",
        ],
    },
)
