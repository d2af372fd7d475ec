# @package _global_
# algo=kdhp_v4 with the Gaussian kernel on the double link: algo=kdhp's width there.
kernel:
  sigma: 3.6
