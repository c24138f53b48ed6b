"""Image statistics that the comparison (`renderer.compare`) and the image fits
(`renderer.inverse`) share: paired errors with confidence bounds from independent batches of
renders (`renderer.statistics.errors`) and image metrics against a reference
(`renderer.statistics.metrics`: relative MSE, SMAPE, PSNR, FLIP). NumPy (and
`flip-evaluator` for FLIP); it imports no other part of the renderer.
"""
