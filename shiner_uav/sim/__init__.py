"""The vectorised swarm simulator and the theory of the paper's Fig. 1; no wall clock."""
