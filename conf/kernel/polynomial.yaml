# eq. (31)
name: polynomial
degree: 2
