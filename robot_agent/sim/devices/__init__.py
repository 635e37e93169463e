"""Emulated devices that the real drivers talk to: the byte-exact RPLIDAR (``rplidar/``)
and a fake GPIO chip (``fake_gpio``)."""
