"""One run, top to bottom: pre-flight checks (`preflight`), the run folder (`folder`), training (`train`), its
writers (`writers`), evaluation on held-out maps (`evaluation`), and loading and playing a finished run
(`play`)."""
