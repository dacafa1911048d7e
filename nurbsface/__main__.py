from nurbsface.app.cli import main

raise SystemExit(main())
