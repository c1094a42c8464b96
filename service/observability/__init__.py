"""What the operator sees of a running service: Prometheus metrics and log lines."""
