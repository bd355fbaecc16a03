"""Fixed point: the firmware's arithmetic spec, quantization, the weight blob and its export."""
