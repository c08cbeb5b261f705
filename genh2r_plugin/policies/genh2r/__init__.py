"""The forecast-aided 4D point-cloud policy of GenH2R (paper section 3.4), as ``--policy.type=genh2r``.

Importing the package registers the config (``genh2r``) and the processor steps, so that LeRobot can
rebuild a saved pipeline from its JSON.
"""

from .configuration_genh2r import GenH2RConfig
from .processor_genh2r import GenH2RPointCloudProcessorStep, make_genh2r_pre_post_processors

__all__ = ["GenH2RConfig", "GenH2RPointCloudProcessorStep", "make_genh2r_pre_post_processors"]
