"""Stop signals of a run: SIGTERM and SIGUSR1 are recorded, and the run loop acts on them.

A handler installed here only records the signal number.  The run loop
(:meth:`cpmpar.simulation.Simulation.run`) checks for a recorded signal collectively before
the first step and after every step.  It then writes a checkpoint, the summary says
``"status": "checkpointed"``, and the run exits with code 75.  SIGUSR1 (the batch
systems' warning signal, e.g. ``#SBATCH --signal=USR1@300``) does the same as SIGTERM: there
is no checkpoint-and-continue.  The job scripts restart the run with ``--restart``.

The CLI installs the handlers as its first action for ``run``, before the scene is loaded
and the particles are generated.  A signal that arrives during start-up is therefore kept,
and acted on before the first step.  This module imports nothing heavy, so the window in
which a signal still has its default action (termination) is only the interpreter's start.
"""
import signal

STOP_SIGNALS = (signal.SIGTERM, signal.SIGUSR1)

_pending = []          # signal numbers received and not yet acted on, in order


def _record(signum, frame):
    _pending.append(signum)


def install():
    """Install the recording handler for :data:`STOP_SIGNALS`.

    Returns ``{signum: previous handler}`` for :func:`restore`.  The dict is empty when
    called outside the main thread, where Python cannot install handlers.
    """
    prev = {}
    for s in STOP_SIGNALS:
        try:
            prev[s] = signal.signal(s, _record)
        except ValueError:      # not the main thread
            pass
    return prev


def restore(prev):
    """Put back the handlers that :func:`install` returned."""
    for s, h in prev.items():
        try:
            signal.signal(s, signal.SIG_DFL if h is None else h)
        except (ValueError, TypeError):
            pass


def pending():
    """The first recorded signal not yet acted on (a signal number), or None."""
    return _pending[0] if _pending else None


def clear():
    """Forget the recorded signals (after the run has acted on them)."""
    del _pending[:]


def name(signum):
    """'SIGTERM' for 15, and so on."""
    try:
        return signal.Signals(signum).name
    except ValueError:
        return str(signum)
