"""bridge: the offboard commander that flies the safe field over MAVLink."""
