"""The four stages, each ``run(workdir, config, progress, ...) -> typed result``: track, fit, sculpt, render."""
