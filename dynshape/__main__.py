from dynshape.cli import main

raise SystemExit(main())
