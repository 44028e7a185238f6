"""The bridge on the blimp's Raspberry Pi Zero 2 W: Zenoh fan commands -> motor-board serial packets, BNO055 -> Zenoh.

Dependencies are kept to eclipse-zenoh, pyserial and pyyaml (no numpy): this package also holds what both ends
of the link share (wire formats, the mixer, thrust tables, typed configuration).
"""
