# eq. (30)
name: linear                # the kernel: gaussian | sigmoid | linear | polynomial | linear_gaussian
