"""The pose -> (texture, displacement) network: its definition, losses, data, training, evaluation, sweep and
ONNX export (the paper's "Training a generative model" and "Metrics and Ablations")."""
