"""The plant: rigid body, rotors, motors, motor control, efficacy loss and sensors (seed 000 §IV, §V-F)."""
