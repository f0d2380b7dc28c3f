"""Robot recordings in (ROS bags → sequence files), robotics viewers out (MCAP for Foxglove/Rerun), BSD training labels from the map."""
