"""numba for the batch's compiled step, where it is installed (``pip install 'forkctl[fast]'``).

``compiled`` and ``inlined`` compile a function with numba (cached on disk), or leave it
plain Python without numba; ``unmanaged`` takes arrays out of numba's reference counting
for a call. ``forkctl.sim.kernel`` (the step) and ``forkctl.sim.draws`` (its noise) are
built on them.
"""

from __future__ import annotations

try:
    import numba
except ImportError:  # the numpy backend needs nothing more
    numba = None


if numba is not None:
    from numba.core import cgutils, types
    from numba.extending import intrinsic

    def _strip(context, builder, of_type, value):
        """``value`` of ``of_type`` with each array's meminfo null (tuples walked)."""
        if isinstance(of_type, types.Array):
            array = context.make_array(of_type)(context, builder, value=value)
            array.meminfo = cgutils.get_null_value(array.meminfo.type)
            return array._getvalue()
        if isinstance(of_type, types.BaseTuple):
            items = [
                _strip(context, builder, item, builder.extract_value(value, k))
                for k, item in enumerate(of_type)
            ]
            return context.make_tuple(builder, of_type, items)
        return value

    @intrinsic
    def unmanaged(typingctx, value):
        """``value``'s arrays (``value`` one, or a tuple of them) without their meminfo:
        numba counts no references to them then. Each reference numba takes and gives
        back is an atomic add on the array's meminfo; in the step's calls, tuples and
        views perf put those two instructions at 43 % of its time. Only for arrays the
        caller holds alive for the whole call, and that nothing here keeps."""
        return value(value), lambda context, builder, signature, args: _strip(
            context, builder, signature.args[0], args[0]
        )
else:

    def unmanaged(value):
        """``value`` as it is: without numba nothing counts references."""
        return value


def compiled(function):
    """``function`` compiled where numba is installed (cached on disk), else as it is."""
    if numba is None:
        return function
    return numba.njit(cache=True, error_model="numpy")(function)


def inlined(function):
    """``compiled``, and inlined into its callers by numba itself (a call that passes
    many arrays costs far more than the little a far lane's judging does)."""
    if numba is None:
        return function
    return numba.njit(cache=True, error_model="numpy", inline="always")(function)
