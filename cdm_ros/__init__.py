"""cdm_ros: Contact Diffusion Model contact localization on a Kinova Gen3.

Packages, from the base up; each imports only its own modules and those below it
(`test/test_package_layers.py` fails on an import that goes up or sideways):

    constants, files, ros_env,  settings defined once; atomic files; local-only DDS;
    speed                       the machine's speed (reference workload, CPU hogs)
    robot, sensor_noise,        the Gen3 (description, kinematics, surfaces); the noise
    clustering                  model the estimators assume; k-means
    observation                 the observation layout and normalisation
    sim | estimation            MuJoCo simulation | the disturbance observer (DOB)
    dataset | qp                training data | the friction-cone QP of eq. (2)
    diffusion                   noise schedule, samplers, the sampling loop
    model                       the torch networks: training and ONNX export
    inference                   the CDM estimator on onnxruntime, with refinement
    runtime                     what the nodes do, without ROS (windows, checks, loops)
    bag                         rosbag2 files (rosbags; no ROS needed)
    nodes                       the ROS 2 nodes (thin adapters), recorder, offline replay
    eval                        the paper's experiments, the PF baseline, scoring
    demo, bench, cli            the `cdm` command and its tools
"""

__version__ = "0.1.0"
