# LQR on the plant's linearization (no learning): the reference controller.
name: lqr
algorithm: lqr
R: ${env.lqr_R}
