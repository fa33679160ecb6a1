"""Array kernels: numpy/scipy only, never pxr. Arrays in, arrays out."""
