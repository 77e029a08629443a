"""EiF perception: knob segmentation, knob-pair pose (the paper's Algorithm 1) and tilt."""
