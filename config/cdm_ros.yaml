# Parameters of every cdm_ros node, with their defaults (each node has the same defaults
# built in, so this file changes nothing until you edit it). `ros2 launch cdm_ros
# cdm.launch.py` gives it to every node (launch argument params_file:=FILE for your
# own copy; the launch arguments seed, refine, period_s, ... override it when given).
# One node: ros2 run cdm_ros cdm_node --ros-args --params-file <this file>.
# `<node> --help` prints the same list; msg_conventions.md documents each parameter.
#
# Every parameter is read once, at startup: they are read-only (`ros2 param set` is
# refused; restart the node with new values). A wrong type or a value out of range
# stops the node at startup with one line naming the parameter (exit status 1); a double
# parameter also takes an integer (1 is 1.0).
#
# No `/**` section, on purpose: rcl applies the sections in the order their names first
# appear, and `-p name:=value` lands in `/**`; with a `/**` section first, a `-p` given
# after this file would lose to the node's own section.
#
# A real robot: set cdm's noise parameters to your sensors' (the defaults are the
# simulated Gen3's joint torque sensors and ATI Mini85 F/T sensor), and
# input_reliability to best_effort (in each node) if your driver publishes best effort.

sim_driver:
  ros__parameters:
    # Write the counts of published messages and the final statistics here (JSON) at
    # exit; '' = none. Expects a string.
    count_file: ""
    # QoS reliability of the subscriptions (best_effort for a driver that publishes best
    # effort). Expects one of reliable, best_effort.
    input_reliability: "reliable"
    # Seed of the scenarios and the sensor noise. Expects an integer in [0, 2147483647].
    seed: 0
    # Scenarios to play (0: forever; N: exit after the last rest). Expects an integer in
    # [0, 2147483647].
    scenarios: 0
    # Publishing rate / 1 kHz (wall clock). Expects a double in [0.001, 1000].
    real_time_factor: 1.0
    # Rest between scenarios (simulated time). Expects a double in [0, 3600] s.
    pause_s: 0.2
    # Add the sensors' noise (cdm_ros.sensor_noise's defaults). Expects a bool (true or
    # false).
    sensor_noise: true
    # Before publishing, wait until /joint_states has this many subscribers and the
    # other topics one (0: start at once). Expects an integer in [0, 1000].
    wait_for_subscribers: 0
    # Longest wait for subscribers (then publishing anyway). Expects a double in [0,
    # 86400] s.
    wait_timeout_s: 60.0

dob:
  ros__parameters:
    # Write the counts of published messages and the final statistics here (JSON) at
    # exit; '' = none. Expects a string.
    count_file: ""
    # QoS reliability of the subscriptions (best_effort for a driver that publishes best
    # effort). Expects one of reliable, best_effort.
    input_reliability: "reliable"
    # Longest time input messages queue before the node takes all of them at once:
    # rclpy's cost per wake (~0.1-0.2 ms on a 2-core machine) is paid once per batch
    # instead of once per message; each message waits at most this long (0 = each as
    # it arrives). Expects a double in [0, 0.1] s.
    input_batch_s: 0.002
    # Momentum observer gain K_J. Expects a double in [0.001, 10000] 1/s.
    gain_joint: 100.0
    # Base wrench observer gain K_B. Expects a double in [0.001, 10000] 1/s.
    gain_base: 100.0
    # Sensor period (the observers' time step). Expects a double in [1e-05, 1] s.
    sample_period_s: 0.001
    # Accepted deviation of a step between joined samples from sample_period_s, as a
    # fraction of it: a shorter step is dropped (spacing_short), a longer one counted
    # (spacing_long). Expects a double in [0, 0.49].
    sample_period_tolerance: 0.25
    # Largest stamp difference between /joint_states and /base_ft joined into one sample
    # (below sample_period_s / 2). Expects a double in [0, 0.5] s.
    pair_tolerance_s: 0.0
    # A larger step between samples restarts the observer. Expects a double in [1e-05,
    # 10] s.
    gap_threshold_s: 0.005
    # Required frame_id of /base_ft. Expects a string.
    ft_frame_id: "base_link"
    # Bias of the base F/T reading [Fx, Fy, Fz, Tx, Ty, Tz], subtracted from every /base_ft
    # sample before the observer (`cdm calibrate` estimates it from a recording at rest).
    # Expects an array of doubles each in [-1000, 1000] N, N m.
    base_ft_bias: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    # Publish /base_wrench_innovation: each sample's F/T reading less the model's
    # prediction of it from the estimate (cdm_node counts a contact that began at the
    # newest sample from it). Expects a bool (true or false).
    publish_innovation: true

cdm:
  ros__parameters:
    # Write the counts of published messages and the final statistics here (JSON) at
    # exit; '' = none. Expects a string.
    count_file: ""
    # QoS reliability of the subscriptions (best_effort for a driver that publishes best
    # effort). Expects one of reliable, best_effort.
    input_reliability: "reliable"
    # Longest time input messages queue before the node takes all of them at once:
    # rclpy's cost per wake (~0.1-0.2 ms on a 2-core machine) is paid once per batch
    # instead of once per message; each message waits at most this long (0 = each as
    # it arrives). Expects a double in [0, 0.1] s.
    input_batch_s: 0.002
    # Exported model folder ('' = the default search: $CDM_MODELS_DIR, the package
    # share, the checkout's models/). Expects a string.
    model_dir: ""
    # Denoiser variant: sdf (the paper's CDM) or nosdf (the ablation without the
    # pointwise SDF FiLM). Expects one of sdf, nosdf.
    variant: "sdf"
    # Seed of the sampler. Expects an integer in [0, 2147483647].
    seed: 0
    # Inference period (wall clock). Expects a double in [0.001, 1] s.
    period_s: 0.016
    # Time a cycle may spend up to the refined estimate; the refinement stops iterating at
    # it and the cycle counts as degraded (degraded_cycles); 0 = period_s - CYCLE_MARGIN_S
    # (2 ms, kept for publishing). Expects a double in [0, 1] s.
    cycle_budget_s: 0.0
    # Least time the budget must leave after the inference for the refinement to start;
    # with less the cycle publishes the raw samples (degraded_cycles, unrefined_cycles).
    # 0 = the refinement always runs: a strict deadline costs dual contacts about twice
    # their error. Expects a double in [0, 1] s.
    refine_min_s: 0.0
    # Physics refinement of the samples (when the engine offers it). Expects a bool
    # (true or false).
    refine: true
    # Growth of a remembered contact force's standard deviation: the force prior of
    # dual estimates after a single contact; 0 = off. Expects a double in [0, 1000] N/s.
    force_prior_n_per_s: 10.0
    # The residuals check the classifier's contact count (a single contact that cannot
    # explain the wrench is refined as two; two that one contact explains are published
    # as one, unless its force jumped from the remembered one's; a tracked pair stays
    # two while it explains the wrench better). Expects a bool (true or false).
    count_check: true
    # Samples tried as the first contact of a dual estimate without history (the pair
    # search of the refinement; 0 = off: the k-means pairing, cheaper). Expects an
    # integer in [0, 64].
    pair_search: 32
    # Publish what each cloud was estimated from, stamped like it:
    # /contact_inputs/joint_state (q, tau_ext) and /contact_inputs/base_wrench, so
    # qp_checker_node inputs:=cdm scores without 1 kHz subscriptions. Expects a bool
    # (true or false).
    publish_inputs: true
    # Join dob_node's /base_wrench_innovation into the window where it comes: a contact
    # that began at the newest sample, which the DOB does not show yet, is counted
    # (false: not subscribed). Expects a bool (true or false).
    use_base_innovation: true
    # Estimate the windows in which a contact began too (false: report them on
    # /contact_state only, for models not trained on them). Expects a bool (true or
    # false).
    estimate_onsets: true
    # Samples per inference (n_p). Expects an integer in [2, 1024].
    n_samples: 64
    # Uniform DDIM steps. Expects an integer in [1, 1000].
    ddim_steps: 10
    # Low-noise DDIM steps after the uniform ones, descending, below the last uniform
    # step; [0] = none (the paper's sampler). Expects an array of integers each in [0,
    # 999].
    ddim_tail: [50, 20, 5]
    # onnxruntime threads per network. Expects an integer in [1, 64].
    threads: 1
    # Where the networks run: cpu, or cuda (onnxruntime's CUDA provider; falls back to the
    # CPU with one warning where it is not available). Expects one of cpu, cuda.
    device: cpu
    # Largest stamp difference of the inputs joined into one sample. Expects a double in
    # [0, 0.5] s.
    pair_tolerance_s: 0.0
    # A larger step between samples empties the window. Expects a double in [1e-05, 10]
    # s.
    gap_threshold_s: 0.005
    # Std of each joint torque sensor (default: the simulated Gen3's; set your robot's).
    # Expects a double in [0.0001, 100] N m.
    joint_torque_noise_nm: 0.1
    # Std of each joint torque sensor, joint_1..joint_7 (`cdm calibrate` estimates them);
    # all 0 = joint_torque_noise_nm on every joint. Expects an array of doubles each in
    # [0, 100] N m.
    joint_torque_noise_per_joint_nm: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    # Std of each force axis of the base F/T sensor (default: the simulated ATI Mini85's
    # resolution). Expects a double in [0.0001, 1000] N.
    base_force_noise_n: 0.25
    # Std of each torque axis of the base F/T sensor (default: the simulated ATI
    # Mini85's resolution). Expects a double in [1e-05, 100] N m.
    base_torque_noise_nm: 0.0125
    # Contact when |F_ext| >= this. Expects a double in [0, 10000] N. Default: from the
    # noise parameters: 10 sigma of the DOB's output (0.993399 with the defaults);
    # uncomment to fix it.
    # contact_force_threshold_n: 0.99
    # Contact when any |tau_ext_j| >= this. Expects a double in [0, 1000] N m. Default:
    # from the noise parameters: 10 sigma of the DOB's output (0.229416 with the
    # defaults); uncomment to fix it.
    # contact_torque_threshold_nm: 0.23
    # An input topic without a valid message for longer (wall clock): /diagnostics WARN.
    # Expects a double in [0.001, 3600] s.
    input_timeout_s: 0.1
    # An input topic without a valid message for longer: /diagnostics STALE (>=
    # input_timeout_s). Expects a double in [0.001, 3600] s.
    input_stale_timeout_s: 1.0
    # Sensor period: joined samples must be this far apart. Expects a double in [1e-05,
    # 1] s.
    sample_period_s: 0.001
    # Accepted deviation of a step between samples from sample_period_s, as a fraction
    # of it. Expects a double in [0, 0.49].
    sample_period_tolerance: 0.25
    # Largest |tau_ext_j| accepted, as a multiple of joint j's actuator limit. Expects a
    # double in [0.01, 100].
    max_joint_torque_factor: 2.0
    # Largest |F_ext| of /external_base_wrench accepted. Expects a double in [0.1,
    # 1e+06] N.
    max_base_force_n: 1000.0
    # Largest |T_ext| of /external_base_wrench accepted. Expects a double in [0.01,
    # 100000] N m.
    max_base_torque_nm: 300.0

qp_checker:
  ros__parameters:
    # Write the counts of published messages and the final statistics here (JSON) at
    # exit; '' = none. Expects a string.
    count_file: ""
    # QoS reliability of the subscriptions (best_effort for a driver that publishes best
    # effort). Expects one of reliable, best_effort.
    input_reliability: "reliable"
    # Longest time input messages queue before the node takes all of them at once:
    # rclpy's cost per wake (~0.1-0.2 ms on a 2-core machine) is paid once per batch
    # instead of once per message; each message waits at most this long (0 = each as
    # it arrives). Expects a double in [0, 0.1] s.
    input_batch_s: 0.005
    # History of q and W_ext_hat kept for the clouds to be scored at their stamps.
    # Expects a double in [0.01, 600] s.
    buffer_s: 2.0
    # Clouds waiting to be scored at most (when scoring falls behind, the oldest are
    # dropped, counted). Expects an integer in [1, 100000].
    max_backlog: 32
    # Samples per cluster in the dual best-of-samples pair search. Expects an integer in
    # [1, 1024].
    top_m: 8
    # k-means seed. Expects an integer in [0, 2147483647].
    seed: 0
    # Largest stamp difference of the inputs joined into one sample. Expects a double in
    # [0, 0.5] s.
    pair_tolerance_s: 0.0
    # Where q and W_ext_hat come from: 'cdm' (what cdm_node estimated each cloud from,
    # /contact_inputs/*, 62.5 Hz) or 'streams' (the 1 kHz /joint_states,
    # /external_joint_torque, /external_base_wrench: scores any estimator's clouds).
    # Expects one of cdm, streams.
    inputs: "cdm"

cdm_recorder:
  ros__parameters:
    # Write the counts of published messages and the final statistics here (JSON) at
    # exit; '' = none. Expects a string.
    count_file: ""
    # QoS reliability of the subscriptions (best_effort for a driver that publishes best
    # effort). Expects one of reliable, best_effort.
    input_reliability: "reliable"
    # Longest time input messages queue before the node takes all of them at once:
    # rclpy's cost per wake (~0.1-0.2 ms on a 2-core machine) is paid once per batch
    # instead of once per message; each message waits at most this long (0 = each as
    # it arrives). Expects a double in [0, 0.1] s.
    input_batch_s: 0.02
    # rosbag2 folder to create (required; must not exist). Expects a string. Given per
    # run on the command line (-p bag:=DIR; the launch file's record:=DIR).
    # bag: ""
    # Topics to record (of the pipeline's: cdm_ros.runtime.topics). Expects an array of
    # strings.
    topics: ["/joint_states", "/base_ft", "/contact_truth", "/external_joint_torque",
             "/external_base_wrench", "/base_wrench_innovation", "/contact_samples",
             "/contact_markers", "/contact_state", "/contact_inputs/joint_state",
             "/contact_inputs/base_wrench", "/contact_score", "/diagnostics"]
    # Storage plugin of the bag. Expects one of mcap, sqlite3.
    storage: "mcap"
    # Folder of the nodes' count files (*.json), stored in the bag's metadata for `cdm
    # score` ('' = none). Expects a string.
    published_counts_dir: ""
