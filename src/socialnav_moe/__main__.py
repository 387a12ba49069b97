from socialnav_moe.cli import main

raise SystemExit(main())
