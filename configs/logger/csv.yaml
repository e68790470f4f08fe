# TorchRL's CSVLogger: one CSV per metric under <run folder>/logs/scalars/
backend: csv
