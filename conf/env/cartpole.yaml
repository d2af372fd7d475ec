# Single-link pendulum on a cart, eq. (28), Googol GLIP parameters (Sec. IV-A).
name: cartpole              # the plant: cartpole | double_cartpole | cartpole_real | double_cartpole_real (the emulated rigs)
action_bound: 10.0          # |u| <= action_bound, m/s^2 (the paper gives none; README)
theta_limit_deg: 12.0       # failure angle (the paper gives none; README)
x_limit: 0.5                # failure cart position, m (the paper gives none; README)
max_steps: 10000            # a trial balanced this long is a success (Sec. IV)
actor_scale: [0.2, 0.2, 0.05, 0.25]   # per-state divisor before the actor, used when algo.actor.scale_inputs
kernel_scale: [0.2, 0.2, 0.1, 0.5]    # per-state divisor before the kernel, used when algo.critic.scale_inputs
lqr_R: 1.0e-6               # LQR reference for J (README: near cheap control, same bound)
