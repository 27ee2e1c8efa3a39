"""mzdpd.kernels"""
