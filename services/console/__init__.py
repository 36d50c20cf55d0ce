"""The web console: watch, steer and judge the robot from a browser (services/console)."""
