//! Debug-utils messenger: validation errors and validation-type warnings are collected per
//! thread (the layer calls back on the thread that made the offending call) so the submit
//! that follows, or a test, can turn them into an error.

use std::cell::RefCell;
use std::ffi::{c_void, CStr};

use ash::vk;

use crate::error::{Result, VkResultExt};

thread_local! {
    static MESSAGES: RefCell<Vec<String>> = const { RefCell::new(Vec::new()) };
}

/// Everything reported on this thread since the last call.
pub(crate) fn take_thread_messages() -> Vec<String> {
    MESSAGES.with(|m| std::mem::take(&mut *m.borrow_mut()))
}

unsafe extern "system" fn callback(
    severity: vk::DebugUtilsMessageSeverityFlagsEXT,
    kind: vk::DebugUtilsMessageTypeFlagsEXT,
    data: *const vk::DebugUtilsMessengerCallbackDataEXT<'_>,
    _user: *mut c_void,
) -> vk::Bool32 {
    let is_error = severity.contains(vk::DebugUtilsMessageSeverityFlagsEXT::ERROR);
    let is_validation_warning = severity.contains(vk::DebugUtilsMessageSeverityFlagsEXT::WARNING)
        && kind.contains(vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION);
    if !(is_error || is_validation_warning) {
        return vk::FALSE;
    }
    // SAFETY: the layer passes a valid callback-data struct whose strings live for the call.
    let text = unsafe {
        if data.is_null() || (*data).p_message.is_null() {
            "<no message>".to_string()
        } else {
            CStr::from_ptr((*data).p_message).to_string_lossy().into_owned()
        }
    };
    let line = format!("[{severity:?} {kind:?}] {text}");
    if std::env::var_os("VKSPLAT_VALIDATION_PRINT").is_some() {
        eprintln!("{line}");
    }
    MESSAGES.with(|m| m.borrow_mut().push(line));
    vk::FALSE
}

pub(crate) struct DebugMessenger {
    loader: ash::ext::debug_utils::Instance,
    messenger: vk::DebugUtilsMessengerEXT,
}

impl DebugMessenger {
    pub(crate) fn new(entry: &ash::Entry, instance: &ash::Instance) -> Result<Self> {
        let loader = ash::ext::debug_utils::Instance::new(entry, instance);
        let info = vk::DebugUtilsMessengerCreateInfoEXT::default()
            .message_severity(
                vk::DebugUtilsMessageSeverityFlagsEXT::WARNING | vk::DebugUtilsMessageSeverityFlagsEXT::ERROR,
            )
            .message_type(
                vk::DebugUtilsMessageTypeFlagsEXT::GENERAL
                    | vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION
                    | vk::DebugUtilsMessageTypeFlagsEXT::PERFORMANCE,
            )
            .pfn_user_callback(Some(callback));
        // SAFETY: instance was created with VK_EXT_debug_utils enabled.
        let messenger =
            unsafe { loader.create_debug_utils_messenger(&info, None) }.vk_ctx("vkCreateDebugUtilsMessengerEXT")?;
        Ok(Self { loader, messenger })
    }
}

impl Drop for DebugMessenger {
    fn drop(&mut self) {
        // SAFETY: created by `new` on an instance that is still alive (Context drops us first).
        unsafe { self.loader.destroy_debug_utils_messenger(self.messenger, None) };
    }
}
