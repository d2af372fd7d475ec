# a linear part beside eq. (32)'s Gaussian: w x . y + exp(-|x - y|^2 / (2 sigma^2)) (the linearized costate 2 P x exactly)
name: linear_gaussian       # the kernel: gaussian | sigmoid | linear | polynomial | linear_gaussian
sigma: 1.8                  # the Gaussian part's width
weight: 1.0                 # w, the linear part's weight
