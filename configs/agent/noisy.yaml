# Lower sensor precisions for noisy sensors (sim=noisy): AgentConfig.for_noise().
defaults:
  - default
  - _self_
p_q: 20.0
p_qd: 20.0
p_v: 0.003
p_vd: 0.0002
sensor_huber: 1.0   # Huber sensory energies beyond 1 standard deviation 1/sqrt(p): a glitching reading moves the belief no more than a 1-sigma error
