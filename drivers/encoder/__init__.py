"""Wheel-encoder board link: line protocol, stream parser, serial/TCP transports, clock mapping.

The board (firmware/) sends cumulative x4 quadrature counts of two wheels; this package turns
them into ``slam.types.WheelTicks`` with host time stamps.
"""
