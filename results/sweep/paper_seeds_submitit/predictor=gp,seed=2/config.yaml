name: s16_paper5_submitit/predictor=gp,seed=2
out_dir: runs
seed: 2
dtype: float64
device: cpu
threads: 1
agent_backend: eager
scale_to_body: true
resume: true
checkpoint_period: 1.0
log_period: 0.01
progress: false
tensorboard: true
figures: false
robot:
  urdf: null
  ee_link: null
  locked_joints: {}
  gravity:
  - 0.0
  - 0.0
  - -9.81
  payload:
    mass: 0.0
    com_offset: null
  camera:
    mode: null
    frame: null
    parent: null
    xyz: null
    rpy: null
    look_at: null
    up:
    - 0.0
    - 0.0
    - 1.0
    fill: 0.8
    samples: 2048
    fx: null
    fy: null
    cx: null
    cy: null
    width: 640
    height: 480
sim:
  engine: builtin
  dt: 0.001
  integrator: semi_implicit_euler
  noise:
    q: 0.0
    qd: 0.0
    v: 0.0
    vd: 0.0
    glitch_rate: 0.0
    glitch_scale: 1000.0
  camera_period: 1
  joint_limits: clamp
  seed: null
  mujoco:
    render_scale: 0.5
    marker_radius: 0.02
    link_radius: 0.01
    min_marker_area: 3.0
g_v:
  kind: gp
  options: {}
  gate: {}
h:
  kind: gp
  options: {}
  gate: {}
learn:
  duration: 5.0
  batch: 32
  sample_period: 0.01
  update_period: 0.05
  qdd_target: auto
  qdd_window: 0.05
  eval_period: 1.0
  heldout_duration: 3.0
  heldout_seed_offset: 1000
  oscillator:
    scaled: true
    options: {}
    rule: {}
    seed_offset: 0
perceive_duration: 2.0
perceive_n_iter: 4
reach_duration: 5.0
reach_goal: null
n_random_goals: 20
image_goals: 10
reach_learn_online: true
oscillator:
  scaled: true
  options: {}
  rule: {}
  seed_offset: 500
online:
  sample_period: 0.01
  update_period: 0.05
  recent_window: 2.0
  qdd_target: auto
  qdd_window: 0.05
  qdd_glitch: replace
  new_fraction: 0.75
  steps_per_update: 20
  lr: null
  average_tau: 0.0
  learn_g_v: false
  readout_window: 0.0
  readout_ridge: 1.0
  change_factor: 0.0
  change_window: 0.5
  change_min_baseline: 3.0
  change_holdoff: 5.0
  change_statistic: mean
agent:
  dt: 0.001
  n_iter: 1
  scheme: predict_correct
  k0: 1.0
  k1: 1.0
  k2: 20000.0
  p_q: 400.0
  p_qd: 200.0
  p_v: 0.002
  p_vd: 0.001
  p_h: 0.02
  act: true
  action_direct: true
  gn_gain: 10000.0
  gn_damping: 0.0001
  action_sensory: none
  k_a: 1.0
  sensory_c: 1.0
  dt_a: 0.05
  torque_limit: null
  goal_form: attractor
  goal_precision: 0.01
  goal_kp: 25.0
  goal_kd: 10.0
  static_goal_precision: 1.0
  goal_ki: 1.0
  goal_i_band: 0.15
  goal_i_max: 0.2
  goal_max_speed: null
  goal_max_accel: null
  goal_speed_fraction: 0.0
  goal_accel_fraction: 0.0
  image_damping: 0.001
  image_null_gain: 1.0
  image_limit_margin: 0.0
  sensor_huber: 0.0
  jvp: reverse
  divergence: flag
  f_max: 10000000000.0
  check_every: 100
