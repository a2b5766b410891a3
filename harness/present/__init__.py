"""Layer 6, present: what a person looks at: figures (plots), the report page's viewer and its
templates. Imports point into the layers below and this one."""
