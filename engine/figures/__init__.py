"""bhq.engine.figures: the figures of a run, of a sweep and of the paper, and animations.

Each figure is made in two halves: its data (NumPy only, plain and picklable) and its
drawing (Matplotlib's Agg, no pyplot), so that a forked drawer can draw while the parent
still computes.

``kit``
    The layout kit: fixed-inch axes, stacked panels, styles, titles, legend bands, log
    axes, PNG encoding; the rules every figure follows.
``view``
    What a panel shows: decimation that keeps every peak, the path's zero set near a run
    (with a zoom), the start-up split of a torque panel.
``data``
    What each figure of a run shows (:func:`~bhq.engine.figures.data.figure_data`) and
    which figures a run has.
``run``
    The figures of a run drawn from their data (``path.png``, ``error.png``, ...).
``histograms``
    The common bins of the sweep's histogram, from the data or from streamed counts.
``sweep``
    The figures of a sweep (success rate against amplitude, final error histogram).
``paper``
    The paper's Figs. 5-10 drawn from their data (the scenarios: :mod:`bhq.engine.paper`).
``worker``
    The forked figure drawers (figures drawn while the run is still being computed).
``animation``
    ``bhq animate``: a GIF (and MP4) of a run folder.

A new figure of a run: its data in ``data``, its drawing in ``run``, its file name in
:data:`~bhq.engine.figures.data.FIGURES`.
"""
