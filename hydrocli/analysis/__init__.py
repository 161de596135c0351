"""Analysis of experiments and stored runs: run loading, import, compare and fit metrics,
identification, frequency response, linearisation and export.  The figures
(hydrocli.analysis.plots) only draw what these modules compute."""
