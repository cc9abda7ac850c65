-- RESULTS.md: every per-run RS / PA-AD cell (gray-box) of the runs evaluated at the full attack budget, at
-- both budgets, which the seed-matched quarter -> full comparisons average.
-- sqlite3 -readonly results/tirl.db < results/full-budget.sql
select r.env, r.defense, r.seed, e.attack, json_extract(e.options, '$.budget') as budget, round(e.mean, 2)
from evaluations e join runs r on r.hash = e.run
where e.threat = 'gray' and e.attack in ('robust-sarsa', 'pa-ad') and r.seed in (1, 2)
  and json_extract(e.options, '$.attack_options') = '{}' and json_extract(e.options, '$.denoiser') is null
  and e.run in (select run from evaluations where json_extract(options, '$.budget') = 1.0)
order by 1, 2, 3, 4, 5;
