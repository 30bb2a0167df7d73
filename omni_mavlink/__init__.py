"""MAVLink: the offboard bridge to a Pixhawk-class flight computer and a flight-computer endpoint."""
