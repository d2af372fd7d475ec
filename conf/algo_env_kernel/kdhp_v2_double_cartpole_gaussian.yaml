# @package _global_
# algo=kdhp_v2 with the Gaussian kernel on the double link: sigma 3.6, as algo=kdhp.
kernel:
  sigma: 3.6
