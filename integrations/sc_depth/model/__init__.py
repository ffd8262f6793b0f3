"""SC-Depth v1's model, as released in SC-SfMLearner-Release: the ResNet encoder (:mod:`.resnet`),
the depth and pose networks (:mod:`.networks`), the view synthesis ``inverse_warp`` (:mod:`.geometry`)
and the losses of Eq. 3.1-3.8 (:mod:`.losses`). See docs/sc_depth_model.md."""
from .geometry import inverse_warp, pose_vec2mat
from .losses import LossWeights, total_loss
from .networks import DispResNet, PoseResNet, normalize_image

__all__ = ["DispResNet", "PoseResNet", "normalize_image", "inverse_warp", "pose_vec2mat", "LossWeights", "total_loss"]
