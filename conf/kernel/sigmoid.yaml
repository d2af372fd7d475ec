# eq. (33); k = 2, theta = 0.5 is the paper's best (Table II)
name: sigmoid
k: 2.0
theta: 0.5
