"""The run folder, the shared contract every tool reads (runlog.py), and what reads it: the run folder's
reader (report_data.py) and the self-contained ``report.html`` with its inline plots."""
