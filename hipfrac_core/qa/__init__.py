"""Segmentation QA (issue 14): flags and review priority of automatic segmentations, reviewer agreement.

:mod:`.flags` turns a segmentation's own evidence into flags and a priority
for the review queue (:class:`hipfrac_core.store.Store`); :mod:`.measure`
gives the quantities a review decision implies (head centre, head radius,
neck width, neck-shaft angle, neck FRI under one reference load);
:mod:`.agreement` measures agreement between reviewers (Bland-Altman,
ICC(2,1)); :mod:`.queue` segments a cohort manifest's new scans on Dask and
queues them with their flags (``hipfrac qa queue MANIFEST.csv``).

:mod:`.measure` and :mod:`.queue` are imported by name (they pull in the
segmentation and FE, or Dask), not from here.
"""
from hipfrac_core.qa.agreement import (
                                       ICC,
                                       BlandAltman,
                                       QuantityAgreement,
                                       bland_altman,
                                       icc_2_1,
                                       quantity_agreement,
                                       reviewer_tables,
)
from hipfrac_core.qa.flags import POPULATION_RANGES, QAFlag, QAResult, flag_segmentation

__all__ = ["QAFlag", "QAResult", "POPULATION_RANGES", "flag_segmentation", "BlandAltman", "ICC", "QuantityAgreement",
           "bland_altman", "icc_2_1", "quantity_agreement", "reviewer_tables"]
