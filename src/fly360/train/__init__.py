"""Training by back-propagation through the differentiable simulator."""
