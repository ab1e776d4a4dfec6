"""What the algorithms and commands share: the TensorBoard callback, evaluation, smoothness, safe loading, the
actuator wrappers, figures, the optional extras and the SB3 internals relied on."""
