"""The paper's stages in order, each a small step with a frozen parameter dataclass.

guidance -> up-sampling -> occlusion proposal -> guided filter -> PPSR -> SGBMP -> confidence
-> depth
"""
from .confidence import ConfidenceParams, apply_threshold, disparity_floor
from .depth import DepthParams, auto_max_depth, depth, point_cloud
from .guidance import GuidanceParams, guide_from_params
from .guided_filter import GuidedFilterParams, guided_filter
from .load import LoadParams, load_pair, read_calibration
from .occlusion import OcclusionParams, occlusion_proposal
from .outputs import OutputSpec, write_outputs
from .pipeline import STAGES, Pipeline, Result
from .ppsr import PPSRParams, ppsr_sigma
from .upsample import UpsampleParams, upsample

__all__ = ["ConfidenceParams", "OutputSpec", "DepthParams", "GuidanceParams", "GuidedFilterParams", "LoadParams",
           "OcclusionParams", "PPSRParams", "Pipeline", "Result", "STAGES", "UpsampleParams",
           "apply_threshold", "auto_max_depth", "depth", "disparity_floor", "guided_filter", "load_pair", "guide_from_params",
           "occlusion_proposal", "point_cloud", "ppsr_sigma", "read_calibration", "upsample",
           "write_outputs"]
