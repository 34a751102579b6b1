# torch_aif.inference.AgentConfig: precisions p_*, belief rates k0/k1/k2, action paths, goal form.
# Values: DESIGN.md section 5 (noise-free sensors). agent.dt follows the simulator step.
dt: ${sim.dt}
p_q: 400.0
p_qd: 200.0
p_v: 0.002
p_vd: 0.001
p_h: 0.02
k0: 1.0
k1: 1.0
k2: 20000.0
scheme: predict_correct  # belief step: predict_correct | euler | implicit (the descent implicit in F's Gauss-Newton curvature: stable at any speed)
predict_jerk: false      # true: the prediction moves mu2 by the model's change of h over the step; with scheme=implicit the belief tracks the UR5 at ~25 rad/s (README: the belief step at speed; opt-in)
act: true
action_direct: true
gn_gain: 10000.0
goal_form: attractor
goal_precision: 0.01
goal_kp: 25.0
goal_kd: 10.0
goal_ki: 1.0         # integral action of a joint goal [1/s] (0 = off): removes the b / goal_kp error a biased h leaves
goal_i_band: 0.15    # [rad] a joint integrates only this close to its goal
goal_i_max: 0.2      # [rad] clamp of the integral offset
torque_limit: null   # null = the URDF effort limits
vd_window: null      # [s] what the camera's vd is: null = the world's (0: the built-in camera's instantaneous J qd; MuJoCo: the frame period, vd being the difference of two detections)
