"""``python -m havefun.data.benchmark``: generate whole splits (:func:`havefun.data.benchmark.generator.main`)."""

from havefun.data.benchmark.generator import main

raise SystemExit(main())
