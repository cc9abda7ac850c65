"""Reports from the results database: a summary, the paper's Tables 2-4 with rliable statistics, cost, plots.

Per environment and evaluation setting (threat, eps, episodes, PGD options): rows = methods (runs grouped by
their config without the seed), columns = Natural, the attacks, Average (natural and the paper's five, as the
paper), Worst (the lowest attacked mean, as the robust-RL literature reports) and Worst (paired): the arms of
one setting play the same episode seeds, so per episode the lowest return over every attack run on it,
averaged; it is never above Worst. A learned attack (RS, PA-AD) run below its full training budget is a column
of its own whose header names the budget. A cell is mean +- std (ddof=0) over seeds of each run's mean return;
the 95% CIs are a percentile bootstrap over seeds (tirl.stats), and a cell is bold only where its CI
lies above every other row's. Attacks that exist only white-box (they score through the agent's own T: the
adaptive searches, worst-of) get a table of their own and never enter a gray-box table; gray-box cells of them
in a database are left out, and the report says how many. The summary gives one line per environment and
method at the paper's eps. Plots: return vs eps per attack for each swept hyperparameter (the paper's bW and
K ablation figures), and training curves from the runs' curves in the database.

The modules, in the order they build on each other: results (the database's runs and cells), rows (what a
table holds), tables (cells with their statistics), summary (the summary and the verdict), blocks (the whole
report as headings and tables), figures (the plots), render (Markdown, LaTeX, JSON, CSV, and the files).
"""

from tirl.report.figures import ablation_methods, ablation_plots, ablation_series, curve_label, training_curves
from tirl.report.render import FORMATS, render, write_report
from tirl.report.results import Results, load_results

__all__ = ["FORMATS", "Results", "ablation_methods", "ablation_plots", "ablation_series", "curve_label",
           "load_results", "render", "training_curves", "write_report"]
