# a linear part beside eq. (32)'s Gaussian: w x . y + exp(-|x - y|^2 / (2 sigma^2)) (the linearized costate 2 P x exactly)
name: linear_gaussian
sigma: 1.8
weight: 1.0
