"""How operators turn exceptions into reports: domain errors verbatim, the rest with a prefix."""

import logging
import traceback

from ..solver.errors import SolverError

log = logging.getLogger(__package__)

# Exceptions whose message is written for the user; anything else is a bug and gets a
# generic prefix plus a console traceback.
DOMAIN_ERRORS = (SolverError, OSError)


def report_exception(operator, exc):
    if isinstance(exc, DOMAIN_ERRORS):
        operator.report({"ERROR"}, str(exc))
    else:
        log.error("DemoBlend internal error:\n%s", traceback.format_exc())
        operator.report({"ERROR"}, f"DemoBlend internal error ({type(exc).__name__}): {exc}; see the console")
    return {"CANCELLED"}
