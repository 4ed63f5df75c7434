"""imavatar: implicit morphable head avatars from monocular videos."""

__version__ = "0.1.0"
