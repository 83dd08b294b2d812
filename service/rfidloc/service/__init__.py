"""The localisation service: Zenoh in, estimator state per entity, poses out."""
