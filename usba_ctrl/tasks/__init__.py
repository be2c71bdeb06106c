"""What the model is used for: the inverse (pressure for a target), the baselines (CBT, PCC) and the comparison with them."""
