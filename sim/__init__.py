"""sim: a PyBullet quadrotor simulator with a PX4-like inner loop (no MAVLink here)."""
