# eq. (30)
name: linear
