from ems_core.cli import main

raise SystemExit(main())
