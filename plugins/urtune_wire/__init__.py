"""The zenoh wire that the zenoh driver (the station) and the bridge plugin (the robot's side)
share: key expressions, the message protocol, bounded parsing, authentication tags, the
session pool, query helpers and the error bodies. Neither side reaches into the other."""
