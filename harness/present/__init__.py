"""Layer 6, present: what a person looks at: figures (plots), what a comparison writes beside its
records (artifacts: EXRs, FLIP maps, strips, viewer layers), the report page's viewer and its
templates. Imports point into the layers below and this one."""
