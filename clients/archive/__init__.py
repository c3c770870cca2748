"""An archive of recordings, processed by ``handgraph batch``: a manifest lists the recordings
(:mod:`.manifest`), each recording is a chain of steps, each step exactly one ``handgraph``
command (:mod:`.steps`), and a runner spreads the recordings over worker processes and reports
on them (:mod:`.runner`). docs/archive.md describes the manifest and the resume rules."""
