# eq. (31)
name: polynomial            # the kernel: gaussian | sigmoid | linear | polynomial | linear_gaussian
degree: 2                   # (1 + x . y)^degree
