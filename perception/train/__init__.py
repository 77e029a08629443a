"""Training of the shipped knob segmentation model (needs the optional ``torch`` dependency).

``python -m perception.train.train --out perception/models/knobseg.onnx`` rebuilds
``perception/models/knobseg.onnx``; see ``perception.train.train`` and
``perception/models/MODEL_CARD.md``. Nothing at run time imports this package.
"""
