# Double-link pendulum on a cart, linear model eq. (34) (Sec. IV-C).
name: double_cartpole       # the plant: cartpole | double_cartpole | cartpole_real | double_cartpole_real (the emulated rigs)
action_bound: 10.0
theta_limit_deg: 12.0
x_limit: 0.5
max_steps: 10000
actor_scale: [0.2, 0.05, 0.05, 0.2, 0.5, 0.5]
kernel_scale: [0.2, 0.05, 0.05, 0.2, 0.5, 0.5]
lqr_R: 1.0e-3               # R = 1e-6 saturates the bound and fails on this plant (measured)
