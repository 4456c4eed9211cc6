from videomocap.cli import main

raise SystemExit(main())
