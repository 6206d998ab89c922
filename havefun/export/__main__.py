"""``python -m havefun.export --vendor-three web/node_modules/three``: refresh the copy of three.js
that ships in havefun/export/three (see :mod:`havefun.export.viewer`)."""

from havefun.export.viewer import _main

_main()
