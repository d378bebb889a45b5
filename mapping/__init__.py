"""Mapping core: kinematics, odometry, compass fusion, scan preprocessing, occupancy grid,
map formats, log readers and evaluation. The core does no I/O and imports no device,
server or sim code.
"""
