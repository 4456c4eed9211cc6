"""Training-only code of the keypoint network (torch): the network (``network``), the data sets
and augmentation (``data``). Nothing at capture time imports this package: the runtime is
``videomocap.detection`` on the exported ONNX file."""
