# eq. (33); k = 2, theta = 0.5 is the paper's best (Table II)
name: sigmoid               # the kernel: gaussian | sigmoid | linear | polynomial | linear_gaussian
k: 2.0                      # tanh(k x . y + theta)
theta: 0.5                  # see k
