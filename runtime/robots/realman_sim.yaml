# Realman RM75-B in MuJoCo, reached only through the mock controller (vendor JSON over TCP on loopback + UDP push).
# RealSense-like camera in front of the arm; actions in the camera frame as in CogACT's Realman setup.
name: realman_sim
robot:
  model: rm75b
  tcp_frame: tcp
driver:
  type: realman
  host: 127.0.0.1
  port: 8080
  udp_ip: 127.0.0.1
  udp_port: 8089
  command_period_s: 0.01
  gripper: controller
cameras:
  - name: realsense
    type: network
    source: cogact/sim/realman/camera
    width: 640
    height: 480
    fps: 30
calibration:
  file: calibrations/realman_sim.yaml
  max_age_hours: 8760
rates:
  control_hz: 100           # movej_canfd high-follow: one frame per 10 ms
  policy_period_s: 0.2
  realtime:                 # runtime/motion/realtime_setup.py; refused settings are logged, never fatal
    priority: 80            # SCHED_FIFO: the loop runs before the simulator and the policy server when due
motion:
  ik_every: 1              # QP IK at 100 Hz; filter, ruckig and guard every tick
  filter_solver: daqp        # cogact-bench control: daqp ~0.55x osqp's time on this QP, same solution
policy:
  # the shipped small CogACT, trained on both sim arms' scripted-expert demonstrations
  # (scripts/train_sim_policy.sh); --policy scripted runs the expert, which reads the sim's object poses
  source: small_model
  checkpoint: ../../policy/weights/cogact_small_sim.pt
  threads: 1                # the model's torch threads: the loop and the simulator share 2 cores
  # bf16 where the CPU computes it natively (AMX / AVX512-BF16; fp32 elsewhere): on the 54 paired held-out attempts
  # of policy/weights/README.md ("realman_sim in bf16") it completes as many as fp32 (43 against 42; 40 by both, 3
  # and 2 by one only), one simulated-time episode runs at 2.6-2.8x real time instead of 2.0x, and in real time the
  # policy's round trip is 71 ms instead of 119
  precision: auto
  instruction: put the red block on the blue plate
  action_frame: camera
  rotation: rpy
  ensemble:
    kind: adaptive
    horizon_k: 2
limits:
  joint_margin_rad: 0.05
  velocity_scale: 0.4
  acceleration_scale: 0.4
  jerk_scale: 0.4
  workspace:
    min: [0.15, -0.40, 0.005]
    max: [0.60, 0.40, 0.55]
  table_height_m: 0.0
  max_step_translation_m: 0.05
  max_step_rotation_rad: 0.3
gripper:
  sticky_repeats: 2
watchdog:
  camera_stale_s: 0.5
  action_stale_s: 0.6
  brake_after_s: 1.2
  # the simulator shares this machine's CPU with the runtime; real profiles keep the default 0.05 s
  driver_silence_s: 0.25
sim:
  scene: realman_table
  seed: 0
  task: put the red block on the blue plate
estop:
  zenoh_key: cogact/estop
  # the operator's e-stop publisher connects here (docs/transport.md, "E-stop"); reset: keyboard r or CAN only
  listen: [tcp/127.0.0.1:7448]
