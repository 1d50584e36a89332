"""Configs to scenes, the ``skyfire`` command line, export, sequences, benchmarks.

``render_sequence`` (:func:`skyfire.pipelines.sequence.render_sequence`) renders a
config's or a function's frames as ``skyfire render`` does."""


def __getattr__(name):
    # the sequence module pulls in the config and export layers: load it on first use
    if name == "render_sequence":
        from .sequence import render_sequence
        return render_sequence
    raise AttributeError(name)


__all__ = ["render_sequence"]
