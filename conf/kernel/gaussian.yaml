# eq. (32); sigma = 1.8 is the paper's best (Table I)
name: gaussian              # the kernel: gaussian | sigmoid | linear | polynomial | linear_gaussian
sigma: 1.8                  # width: exp(-|x - y|^2 / (2 sigma^2)) on states divided by env.kernel_scale
