"""Agent models: linear discrete-time agents and uncertain strict-feedback agents."""
