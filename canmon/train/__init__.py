"""Training, export and evaluation of the classifiers (the only place canmon imports torch).

- :mod:`canmon.train.nets`: the networks (paper LeNet, production CNN, RBF network), no I/O.
- :mod:`canmon.train.data`: simulated splits and their feature tensors.
- :mod:`canmon.train.fit`: ``TrainConfig``, ``fit``, checkpoints.
- :mod:`canmon.train.export`: ONNX export (one file), static INT8 quantization, model card.
- :mod:`canmon.train.evaluate`: metrics, tables and figures for ``docs/results.md``.
- :mod:`canmon.train.residual`: the residual model's training (``make residual``, ``canmon learn``).
- :mod:`canmon.train.finetune`: the shipped CNN fine-tuned on recorded windows (``canmon learn``).
"""
