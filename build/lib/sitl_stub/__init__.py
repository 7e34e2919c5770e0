"""sitl_stub: a MAVLink kinematic vehicle simulator with ArduCopter and PX4 personalities."""
