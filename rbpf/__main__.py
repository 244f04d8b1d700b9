from rbpf.cli import main

raise SystemExit(main())
