"""The on-disk subject format (``docs/DATA.md``): :mod:`~havefun.data.format.schema` (types, checks,
the normal-map codec, :func:`frames_to_batch`), :mod:`~havefun.data.format.writer` (the atomic
writer), :mod:`~havefun.data.format.loader` (the validating loader); the shell tools
``python -m havefun.data.format.validate`` and ``python -m havefun.data.format.contact_sheet``.
"""

from havefun.data.format import loader, schema, writer
from havefun.data.format.loader import *  # noqa: F401,F403 (its __all__)
from havefun.data.format.schema import *  # noqa: F401,F403 (its __all__)
from havefun.data.format.writer import *  # noqa: F401,F403 (its __all__)

# the public names are the submodules' own lists, not a copy of them
__all__ = [*loader.__all__, *schema.__all__, *writer.__all__]
