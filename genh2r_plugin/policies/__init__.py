"""LeRobot policies of this plugin, one folder each in LeRobot's own layout."""
