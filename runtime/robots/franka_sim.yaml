# Franka FR3 in MuJoCo, reached only through franky-sim (the libfranka protocol on loopback) and the franky driver.
# The task scene (table, objects, Kinect-like camera to the arm's right) runs inside franky-sim; its camera frames
# cross to the runtime over zenoh as a networked camera's would.
name: franka_sim
robot:
  model: fr3
  tcp_frame: tcp
driver:
  type: franky
  host: 127.0.0.1
  realtime: ignore          # no PREEMPT_RT kernel in simulation
  relative_dynamics_factor: 1.0   # franky must not cap below the stack's own limits (ruckig owns them)
cameras:
  - name: kinect
    type: network
    source: cogact/sim/franka/camera
    width: 640
    height: 576
    fps: 12                 # what the simulator renders and publishes on this CPU
    # the workspace square the policy sees (drivers/cameras/crop.py): every object's layout lies in it; from the
    # whole 576-pixel square a 5 cm block is 3-4 pixels at the model's 128, from this one 6-7
    crop: [120, 184, 352]
rates:
  control_hz: 250           # the real arm runs 500; here franky-sim needs the second core to itself
  policy_period_s: 0.2
  realtime:                 # runtime/motion/realtime_setup.py; refused settings are logged, never fatal
    priority: 80            # SCHED_FIFO: the loop runs before the simulator and the policy server when due
motion:
  ik_every: 2              # QP IK at 125 Hz; filter, ruckig and guard every tick
  filter_solver: daqp        # cogact-bench control: daqp ~0.55x osqp's time on this QP, same solution
  # franky-sim falls behind real time when the 2-core machine is loaded, so the simulated arm can trail the
  # wall-clock command stream by up to ~0.3 rad at speed; a real arm keeps the default (or tighter)
  following_error_rad: 0.5
policy:
  # the shipped small CogACT, trained on both sim arms' scripted-expert demonstrations
  # (scripts/train_sim_policy.sh); --policy scripted runs the expert, which reads the sim's object poses
  source: small_model
  checkpoint: ../../policy/weights/cogact_small_sim.pt
  threads: 1                # the model's torch threads: the loop and the simulator share 2 cores
  # bf16 where the CPU computes it natively (AMX / AVX512-BF16; fp32 elsewhere): the model's ~150 ms per chunk in
  # fp32 beside franky-sim held the simulator to 0.73-0.81x real time on a 2-core machine; at 60-100 ms it ran at
  # 0.84-1.00x (0.69-0.92x while the VM was slower), which the run's summary reports
  precision: auto
  instruction: put the red block on the blue plate
  action_frame: base        # CogACT's Franka setup: actions in the robot frame
  rotation: rpy
  ensemble:
    kind: adaptive
    horizon_k: 2
limits:
  joint_margin_rad: 0.05
  velocity_scale: 0.5
  acceleration_scale: 0.5
  jerk_scale: 0.5
  workspace:
    min: [0.20, -0.40, 0.005]
    max: [0.75, 0.40, 0.60]
  table_height_m: 0.0
  max_step_translation_m: 0.05
  max_step_rotation_rad: 0.3
gripper:
  sticky_repeats: 2
  grasp_force_n: 20
watchdog:
  camera_stale_s: 0.5
  action_stale_s: 0.6
  brake_after_s: 1.2
  # the simulator shares this machine's CPU with the runtime; real profiles keep the default 0.05 s
  driver_silence_s: 0.25
sim:
  scene: franka_table
  seed: 0
  task: put the red block on the blue plate
estop:
  zenoh_key: cogact/estop
  # the operator's e-stop publisher connects here (docs/transport.md, "E-stop"); reset: keyboard r or CAN only
  listen: [tcp/127.0.0.1:7448]
