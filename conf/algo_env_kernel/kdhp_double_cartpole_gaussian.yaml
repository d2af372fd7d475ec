# @package _global_
# algo=kdhp with the Gaussian kernel on the double link: sigma 3.6 in kernel_scale units (the dictionary
# stays near 90 elements instead of filling its 300), chosen with algo_env/kdhp_double_cartpole.yaml's
# prior and ALD threshold on seeds 11000-11019 (docs/results/double_link_tuning.md).
kernel:
  sigma: 3.6
