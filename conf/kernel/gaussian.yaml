# eq. (32); sigma = 1.8 is the paper's best (Table I)
name: gaussian
sigma: 1.8
