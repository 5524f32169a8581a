"""The benchmark suite: problems x solvers x seeds at equal evaluation budgets (`runner`), the
problems (`problems`), COCO-style metrics (`metrics`), the report (`report`), the
objective/damping Pareto front (`pareto`) and the ``hinf-opt bench`` parser (`cli`)."""
