"""The policy: the ONNX model contract (metadata, checks, building a model file), the ONNX
Runtime Q-policy with epsilon-greedy and turn commitment, and the reactive rule."""
