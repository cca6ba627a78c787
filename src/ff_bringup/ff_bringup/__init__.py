"""Pipeline runner, rosbag2 (MCAP) recorder, replay and report of the feedforward servo
pipeline."""
