"""cdm_ros: Contact Diffusion Model contact localization on a Kinova Gen3."""

__version__ = "0.1.0"
