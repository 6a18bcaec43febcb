"""The ground side: swarm status and commands from a ground station, and the preflight check."""
