"""DeepVO (Wang et al., ICRA 2017): supervised recurrent convolutional visual odometry, the learned baseline.

Modules: :mod:`.model` (Table I's CNN, two LSTM layers, the pose head), :mod:`.data` (random-length
sub-sequences with ground-truth relative poses, photometric augmentation with augundo), :mod:`.options`,
:mod:`.trainer` (Eq. 5, Adagrad, early stop, exact resume), :mod:`.evaluate` (odometry on the test
sequences). ``python -m integrations.deepvo train|eval``; docs/odometry_baselines.md.
"""
