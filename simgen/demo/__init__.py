"""``simgen demo``: a small dataset end to end, with a Markdown/HTML report
(:mod:`~simgen.demo.run`; figures and tables in :mod:`~simgen.demo.report`)."""
