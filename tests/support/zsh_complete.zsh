# What zsh's own completion system offers for a command line, one match per line.
# Usage: zsh -f tests/support/zsh_complete.zsh DIR 'fomo-eval run --rec'
# DIR holds the completion function (_fomo-eval). An interactive zsh runs under a pseudo-terminal
# (zsh/zpty); compinit loads DIR's function; the line is typed and TAB pressed, as a user would.
# `compadd` is wrapped to print each match it is given, marked by \x01; a post-completion hook
# prints \x02 when the completion is over, so the matches are read up to it.
zmodload zsh/zpty || exit 3
TERM=dumb zpty shell zsh -f -i
zpty -w shell "PS1=''; fpath=($1 \$fpath); autoload -U compinit; compinit -u -D"
zpty -w shell 'compadd () { local -a m; builtin compadd -O m "$@"; print -rl -- $'"'"'\x01'"'"'${^m}; builtin compadd "$@" }'
zpty -w shell 'comppostfuncs=(done_hook); done_hook () { print -r -- $'"'"'\x02'"'"'; compstate[insert]=""; compstate[list]="" }'
zpty -w -n shell "$2"$'\t'
typeset -A seen
while zpty -r shell line; do
  [[ $line == *$'\x02'* ]] && break
  if [[ $line == *$'\x01'* ]]; then
    match=${${line#*$'\x01'}%%$'\r'*}
    # _arguments may offer a match twice (once per group it tries).
    (( ${+seen[$match]} )) || { seen[$match]=1; print -r -- $match; }
  fi
done
zpty -d shell
