"""vtgrasp runtime: the command-line tool, the robot-side daemon and its HTTP API, configs, the sim collection driver."""
