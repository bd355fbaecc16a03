"""Learning: models, the dataset layer, training, comparison, evaluation and ONNX export."""
