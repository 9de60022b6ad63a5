"""Robot and camera drivers for spjctl, registered in the ``spjctl.drivers`` entry-point group."""
