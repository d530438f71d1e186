"""ament_python build script for cdm_ros (also a plain pip-installable package).

``colcon build`` (ament_python) and ``pip install [-e] .[ros,train,dev]`` both use this
file. Exact versions of every dependency live in ``constraints.txt``; install with
``pip install -c constraints.txt -e '.[ros,train,dev]'`` (``make venv`` does this).
"""

import os
from glob import glob

from setuptools import find_namespace_packages, setup

package_name = 'cdm_ros'
here = os.path.dirname(os.path.abspath(__file__))


def tree_data_files(src_dir, dest_dir):
    """(dest, [files]) pairs for every file under ``src_dir``, keeping the layout.

    Paths are relative to this file (setuptools requires relative data_files
    sources); a missing ``src_dir`` (e.g. no models shipped yet) yields nothing.
    """
    entries = []
    root = os.path.join(here, src_dir)
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith('.') and d != '__pycache__')
        files = sorted(
            os.path.relpath(os.path.join(dirpath, f), here)
            for f in filenames
            if not f.startswith('.')
        )
        if files:
            rel = os.path.relpath(dirpath, root)
            dest = dest_dir if rel == os.curdir else os.path.join(dest_dir, rel)
            entries.append((dest, files))
    return entries


def rel_glob(pattern):
    return sorted(os.path.relpath(p, here) for p in glob(os.path.join(here, pattern)))


data_files = [
    ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
    # The licences travel with the package (Kinova's, for their meshes, also sits beside
    # the meshes in the Python package).
    ('share/' + package_name, ['package.xml', 'LICENSE', 'NOTICE']),
]
launch_files = rel_glob('launch/*.launch.py')
if launch_files:
    data_files.append(('share/' + package_name + '/launch', launch_files))
config_files = rel_glob('config/*.yaml')
if config_files:  # the nodes' parameter file(s), read by launch/cdm.launch.py
    data_files.append(('share/' + package_name + '/config', config_files))
rviz_files = rel_glob('rviz/*.rviz')
if rviz_files:  # RViz configuration, used by launch/cdm.launch.py rviz:=true
    data_files.append(('share/' + package_name + '/rviz', rviz_files))
data_files += tree_data_files('models', 'share/' + package_name + '/models')

ROS_WHEELS = [
    'ros-rclpy',
    'ros-sensor-msgs',
    'ros-geometry-msgs',
    'ros-visualization-msgs',
    'ros-std-msgs',
    'ros-diagnostic-msgs',
    'ros-rmw-fastrtps-cpp',
]

setup(
    name=package_name,
    version='0.1.0',
    # Every folder under cdm_ros/ is a package, with or without an __init__.py (a
    # subpackage missing one would otherwise silently drop out of wheels and colcon
    # installs while still importing from the source tree). This also makes the robot
    # description folders (data-only) packages, so their files ship inside the Python
    # package, next to the loaders, and setuptools neither skips nor warns about them.
    packages=find_namespace_packages(
        include=[package_name, package_name + '.*'], exclude=['*.__pycache__']
    ),
    package_data={
        package_name + '.robot.description': ['*.urdf', '*.npz'],
        package_name + '.robot.description.meshes': ['*.obj'],
        package_name + '.robot.description.meshes.convex': ['*.obj'],
        package_name + '.robot.description.meshes.kinova': ['*.STL', 'LICENSE'],
    },
    data_files=data_files,
    python_requires='>=3.10',
    install_requires=[
        'numpy',
        'scipy',
        'mujoco',
        'pin',
        'proxsuite',
        'onnxruntime',
        'rosbags',
        'ruamel.yaml',  # bag/reader.py (metadata.yaml); rosbags needs it too
        'tqdm',
        'matplotlib',
    ],
    extras_require={
        'ros': ROS_WHEELS,
        # Always this exact torch: `pip install torch==2.13.0` takes the CPU build
        # that lies on the dev/CI machines' disk; anything looser downloads GBs.
        'train': ['torch==2.13.0', 'onnx'],
        'dev': ['pytest', 'ruff', 'scikit-image', 'trimesh', 'pymeshlab', 'coacd'],
        'ray': ['ray'],
    },
    zip_safe=True,
    # A placeholder team address until a maintainer is named (package.xml says the same).
    maintainer='cdm_ros team',
    maintainer_email='cdm-ros@users.noreply.github.com',
    description=(
        'Contact Diffusion Model: contact localization on a Kinova Gen3 from proprioception'
    ),
    license='Apache-2.0',
    # No tests_require: setuptools >= 72 dropped `setup.py test` and warns "Unknown
    # distribution option" for it; pytest comes with the 'dev' extra (and package.xml's
    # test_depend under colcon).
    entry_points={
        'console_scripts': [
            'sim_driver_node = cdm_ros.nodes.sim_driver_node:main',
            'dob_node = cdm_ros.nodes.dob_node:main',
            'cdm_node = cdm_ros.nodes.cdm_node:main',
            'qp_checker_node = cdm_ros.nodes.qp_checker_node:main',
            'composed_node = cdm_ros.nodes.composed_node:main',
            'cdm = cdm_ros.cli:main',
        ],
    },
)
