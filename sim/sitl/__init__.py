"""sim.sitl: the MAVLink 2 vehicle endpoint that makes a simulated vehicle behave like PX4 SITL."""
