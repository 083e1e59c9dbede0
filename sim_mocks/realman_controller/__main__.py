"""`python -m sim_mocks.realman_controller --port P --udp-port U --seed S ...` (see server.build_parser)."""

import sys

from runtime.child_process import watch_lifeline

if __name__ == "__main__":
    watch_lifeline()  # started by the stack: die with the parent
    from sim_mocks.realman_controller.server import main  # MuJoCo loads after the lifeline watch

    sys.exit(main(sys.argv[1:]))
