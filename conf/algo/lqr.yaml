# LQR on the plant's linearization (no learning): the reference controller.
name: lqr                   # this config's name (the run directory's prefix)
algorithm: lqr              # the registered algorithm that runs it (torchrl_kdhp.algorithms)
R: ${env.lqr_R}             # the control weight of LQR's cost (Q is the plant's)
