import sys

from socialnav_moe.worker import delegate

code = delegate(sys.argv[1:])  # the workflow's fork server runs the job, where there is one
if code is None:
    from socialnav_moe.cli import main

    code = main()
raise SystemExit(code)
