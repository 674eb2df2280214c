"""Perception: sensor readings and their checks, the band minimum and IR fusion, the Kalman
filters, and the short-term memory stack. One implementation for training and the robot."""
