from comanip.cli import main

raise SystemExit(main())
