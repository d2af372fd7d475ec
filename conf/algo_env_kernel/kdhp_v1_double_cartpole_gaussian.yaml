# @package _global_
# algo=kdhp_v1 with the Gaussian kernel on the double link: sigma 3.6.
kernel:
  sigma: 3.6
