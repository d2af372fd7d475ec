# LQR on the plant's linearization (no learning): the reference controller.
name: lqr
R: ${env.lqr_R}
