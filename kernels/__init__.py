"""Kernel sources for warpframe: Warp kernels (``*.py``) and OpenCL C (``*.cl``).

This package is installed as ``warpframe.kernels``. It holds kernels and the constant filter
bank they read, and imports nothing from the rest of warpframe.
"""
