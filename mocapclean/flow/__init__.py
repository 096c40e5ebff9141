"""The smoothing flow of curves in shape space: elastic averaging, the flow (2) with the restoring force,
curve quantities (4) and (3), the rigid channel and windows for long captures."""
