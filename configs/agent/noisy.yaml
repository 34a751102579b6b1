# Lower sensor precisions for noisy sensors (sim=noisy): AgentConfig.for_noise().
defaults:
  - default
  - _self_
p_q: 20.0
p_qd: 20.0
p_v: 0.003
p_vd: 0.0002
sensor_huber: 1.0   # Huber sensory energies beyond 1 standard deviation 1/sqrt(p): a glitching reading moves the belief no more than a 1-sigma error
goal_speed_fraction: 1.0   # the goal's attractor cruises at no more than the URDF velocity limits (goals.attractor_acceleration): with the weak encoder precisions above, a belief asked for more speed than the arm makes runs ahead of it (UR5, 7 of its hardest goals: 1/7 -> 7/7 reached); on the default arm it never binds from the home posture (reference speed <= 3.0 of 5 rad/s)
