"""Safety below the policy: the shield that vetoes forward into what is close, and the
near-field memory of close returns that have left every sensor's view."""
