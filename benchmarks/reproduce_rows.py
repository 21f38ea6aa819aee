"""The row ledger of the FAUST_r reproduce table: which further learned models it shows.

``benchmarks/reproduce.py --from_committed`` passes :data:`EXTRA_LEARNED` to
:func:`dfmjax.rerender.render_committed` and :func:`dfmjax.rerender.extra_learned_rows`, so the
list of rows the results tables show is the benchmarks' to keep, not the installed package's.
Add a row here when its evaluation record (``experiments/evaluate.py --out``) is committed
under ``benchmarks/results``; a row whose record file is not there is not shown.
"""

#: Further learned rows of the reproduce table, after the committed checkpoint's:
#: (row name, evaluation record file in benchmarks/results), each shown when its file is committed.
EXTRA_LEARNED = (
    ("Ours, WKS input (dfmjax default model; trained on 000-069)", "faust_wks_test380.json"),
    ("Ours, no labels (unsupervised, mirror branch; trained on 000-069)", "faust_unsup_mirror_test380.json"),
    ("Ours, WKS input, feature-guided ZoomOut (w = 0.5, step 5: chosen on validation)",
     "faust_wks_fg05s5_test380.json"),
    ("Ours, WKS input, feature-guided ZoomOut with involutive self maps, symmetric = direct o self "
     "(validation's best by 1-3%; not shipped)", "faust_wks_fg05s5_sd_test380.json"),
    ("Ours, WKS input, the paper's 10,000 steps (trained on 000-069), feature-guided ZoomOut (w = 0.5, step 5)",
     "faust_wks10k_fg05s5_test380.json"),
    ("Ours, WKS input, faust_wks's settings retrained on all of 000-079, feature-guided ZoomOut (w = 0.5, step 5)",
     "faust_wks_full_fg05s5_test380.json"),
    ("Ours, WKS input, the point loss at weight 3 (faust_wks_point_w3.0, trained on 000-069; weight chosen on "
     "validation), feature-guided ZoomOut (w = 0.5, step 5)", "faust_wks_point3_fg05s5_test380.json"),
    ("Ours, WKS input, the point loss at weight 3 on the paper's 10,000 steps (faust_wks_point_10k, trained on "
     "000-069; final step chosen on validation), feature-guided ZoomOut (w = 0.5, step 5)",
     "faust_wks_point10k_fg05s5_test380.json"),
    ("Ours, WKS input, faust_wks_point_10k's settings retrained on all of 000-079 (the protocol's last step), "
     "feature-guided ZoomOut (w = 0.5, step 5)", "faust_wks_point10k_all_fg05s5_test380.json"),
    ("Ours, WKS input, faust_wks_point_10k_all, feature-guided ZoomOut with the self maps at their own weight "
     "(w = 0.5, self maps 1.0 kept involutions, step 5: chosen on validation)",
     "faust_wks_point10k_all_fg05s5_self10inv_test380.json"),
    ("Ours, WKS input, a 50 x 50 functional-map layer (faust_wks_point_10k_k50, trained on 000-069; chosen on "
     "validation for the raw maps), feature-guided ZoomOut as the row above", "faust_wks_point10k_k50_fg05s5_self10inv_test380.json"),
    ("Ours, WKS input, faust_wks_point_10k_all refined as two rows above, then each symmetric map re-chosen as the "
     "medoid of its routes through the pair's direct and self maps (pair consensus: chosen on validation)",
     "faust_wks_point10k_all_fg05s5_self10inv_sympair_test380.json"),
    ("Ours, the shipped default: exactly what Matcher.pretrained().match returns (faust_wks_point_all, the guided "
     "refinement, the axiomatic candidate chosen per map by the label-free energy)", "default_test380.json"),
    ("Ours, WKS input, the 50 x 50 layer retrained on all of 000-079 (faust_wks_point_10k_k50_all), refined as the "
     "row above", "faust_wks_point10k_k50_all_fg05s5_self10inv_sympair_test380.json"),
    ("Ours, no label anywhere (unsupervised, mirror branch, 3,000 steps on 000-069; step chosen by the label-free "
     "loss on 070-079), the guided refinement on 2,000 samples with the axiomatic candidate",
     "faust_unsup_labelfree3k_guided2000_test380.json"),
)
