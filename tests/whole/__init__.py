"""End-to-end tests that drive many wings at once (through the CLI, the demo, real processes): a new user's mistakes, truth over the wire, hostile input, attacks, fuzzing."""
