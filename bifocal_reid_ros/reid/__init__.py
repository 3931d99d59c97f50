"""Person re-identification core: features, metric learning, data sets, evaluation."""
