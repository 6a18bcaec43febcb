"""The pure core: the shiner rule, its parameters, fields, neighbour search, geodesy.

Nothing here does I/O: numpy in, numpy out, randomness only through a
`numpy.random.Generator` passed in.
"""
