"""Pipeline runner, rosbag2 (MCAP) recorder, replay and report for the feedforward servo pipeline."""
